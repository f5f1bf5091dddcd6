//! Line charts for papers: one column wide (3.5 in), 8-9 pt text in an embedded font, lines that
//! differ in colour (a colour-blind-safe palette), dash and marker, legends above the data, log
//! axes labelled over their whole range; written as PNG (300 dpi), SVG and PDF.

use std::path::Path;
use std::sync::OnceLock;

use plotters::coord::combinators::BindKeyPoints;
use plotters::coord::ranged1d::{Ranged, ValueFormatter};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::canvas::{write_formats, Drawing};
use crate::ReportError;

/// DejaVu Sans, embedded so rendering never depends on system fonts
/// (licence: `assets/README.md`).
pub(crate) static FONT_BYTES: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Font family name the embedded font is registered under. Plotters' own
/// defaults (mesh labels, legend) also ask for `"sans-serif"`.
pub(crate) const FONT_FAMILY: &str = "sans-serif";

/// Width of a figure: one column of a two-column paper (IEEE: 3.5 in), pt.
pub const COLUMN_WIDTH_PT: f64 = 252.0;
/// Height of one chart panel (its plotting area, ticks and axis names; a title and the legend
/// rows come on top), pt.
pub const PANEL_HEIGHT_PT: f64 = 150.0;
/// Resolution of the PNG, pixels per inch (the SVG is drawn on the same canvas and sized in pt).
pub const PNG_DPI: f64 = 300.0;
/// Canvas units (PNG pixels, SVG user units) per pt.
pub(crate) const SCALE: f64 = PNG_DPI / 72.0;
/// Text sizes, pt: tick labels and legend entries; axis names and titles.
const TICK_PT: f64 = 8.0;
const LABEL_PT: f64 = 9.0;

/// What a line is to its reader.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Role {
    /// Data: the next colour, dash pattern and marker of the palette.
    #[default]
    Data,
    /// A reference the data is compared with (e.g. q̂(t)): black, dashed, drawn over the data.
    Reference,
}

/// One line on a chart.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Series {
    /// Legend entry (an empty label gets no entry); `_{...}` sets a subscript (`r_{ff}`).
    pub label: String,
    /// X values; must be as long as `y`.
    pub x: Vec<f64>,
    /// Y values; must be as long as `x`.
    pub y: Vec<f64>,
    /// How it is drawn.
    pub role: Role,
}

impl Series {
    /// A data series.
    pub fn new(label: impl Into<String>, x: Vec<f64>, y: Vec<f64>) -> Self {
        Self { label: label.into(), x, y, role: Role::Data }
    }

    /// A reference series ([`Role::Reference`]).
    pub fn reference(label: impl Into<String>, x: Vec<f64>, y: Vec<f64>) -> Self {
        Self { label: label.into(), x, y, role: Role::Reference }
    }
}

/// A chart: one or more series sharing axes.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Figure {
    /// Caption above the chart.
    pub title: String,
    /// X axis description (`_{...}` for subscripts, as in labels).
    pub x_label: String,
    /// Y axis description.
    pub y_label: String,
    /// Log-scale y axis; points with `y <= 0` are then dropped.
    pub log_y: bool,
    /// The lines to draw, data in palette order, references over them.
    pub series: Vec<Series>,
}

/// Line colours: Okabe and Ito's palette, distinguishable with every common colour-vision
/// deficiency (its yellow, faint on white, last), cycled beyond eight.
pub(crate) const COLOURS: [RGBColor; 8] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(0, 0, 0),
    RGBColor(240, 228, 66),
];

/// Dash patterns of the data series, `(dash, gap)` pt (`None`: solid), cycled with the colours,
/// so that lines differ without colour too.
const DASHES: [Option<(f64, f64)>; 4] = [None, Some((4.0, 2.0)), Some((1.2, 1.6)), Some((7.0, 2.0))];

/// Markers of the data series, cycled; a line carries about [`MARKERS_PER_LINE`] of them.
#[derive(Debug, Clone, Copy)]
enum Marker {
    Circle,
    Square,
    TriangleUp,
    Diamond,
    TriangleDown,
    Cross,
    Plus,
}
const MARKERS: [Marker; 7] = [
    Marker::Circle,
    Marker::Square,
    Marker::TriangleUp,
    Marker::Diamond,
    Marker::TriangleDown,
    Marker::Cross,
    Marker::Plus,
];
const MARKERS_PER_LINE: usize = 7;
/// Marker size (half width), line widths, pt.
const MARKER_PT: f64 = 1.9;
const LINE_PT: f64 = 0.9;
const REFERENCE_LINE_PT: f64 = 0.8;

/// Canvas units of `pt` points.
fn u(pt: f64) -> i32 {
    (pt * SCALE).round() as i32
}

/// The style of the `k`-th data series.
#[derive(Debug, Clone, Copy)]
struct LineStyle {
    colour: RGBColor,
    dash: Option<(f64, f64)>,
    marker: Option<Marker>,
    width_pt: f64,
}

impl LineStyle {
    fn data(k: usize) -> Self {
        Self {
            colour: COLOURS[k % COLOURS.len()],
            dash: DASHES[k % DASHES.len()],
            marker: Some(MARKERS[k % MARKERS.len()]),
            width_pt: LINE_PT,
        }
    }

    fn reference() -> Self {
        Self { colour: RGBColor(0, 0, 0), dash: Some((3.0, 1.5)), marker: None, width_pt: REFERENCE_LINE_PT }
    }
}

/// Splits `text` into runs of normal and subscript text (`_{...}`; an unclosed brace runs to
/// the end). `(text, is_subscript)`.
fn rich_runs(text: &str) -> Vec<(String, bool)> {
    let mut runs = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find("_{") {
        if i > 0 {
            runs.push((rest[..i].to_string(), false));
        }
        let after = &rest[i + 2..];
        let j = after.find('}').unwrap_or(after.len());
        runs.push((after[..j].to_string(), true));
        rest = &after[(j + 1).min(after.len())..];
    }
    if !rest.is_empty() {
        runs.push((rest.to_string(), false));
    }
    runs
}

/// `text` without its markup (what a search of the SVG finds).
pub fn plain_text(text: &str) -> String {
    rich_runs(text).into_iter().map(|(t, _)| t).collect()
}

/// Where [`draw_rich`] puts text relative to its point.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Place {
    /// Starts at the point, centred on it vertically.
    Left,
    /// Centred on the point.
    Centre,
}

fn font<'a>(size_pt: f64) -> TextStyle<'a> {
    // plotters sizes text by its line height, 1.24 em (the SVG backend divides it back).
    TextStyle::from((FONT_FAMILY, size_pt * 1.24 * SCALE).into_font())
}

/// `text` cut where a letter carries a combining circumflex (U+0302, as in q̂): `(piece,
/// hatted)`, a hatted piece being the one letter under it. The font's circumflex is drawn by
/// hand over its letter ([`draw_rich`]): the bitmap backend places combining marks after it.
fn hat_pieces(text: &str) -> Vec<(String, bool)> {
    let mut pieces = Vec::new();
    let mut plain = String::new();
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        if chars.peek() == Some(&'\u{302}') {
            chars.next();
            if !plain.is_empty() {
                pieces.push((std::mem::take(&mut plain), false));
            }
            pieces.push((c.to_string(), true));
        } else if c != '\u{302}' {
            plain.push(c);
        }
    }
    if !plain.is_empty() {
        pieces.push((plain, false));
    }
    pieces
}

/// Width of one piece of text (no markup) at `size_pt`, canvas units.
fn piece_width(text: &str, size_pt: f64) -> i32 {
    font(size_pt).font.box_size(text).map_or(0, |(w, _)| w as i32)
}

/// Draws `text` (with `_{...}` subscripts and combining circumflexes) at `at`, horizontal, or
/// upright along the y axis (reading upwards) with `vertical`.
fn draw_rich<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    text: &str,
    at: (i32, i32),
    size_pt: f64,
    place: Place,
    vertical: bool,
) -> Result<(), String> {
    let width = text_width(text, size_pt);
    let offset = match place {
        Place::Left => 0,
        Place::Centre => width / 2,
    };
    let mut cursor = -offset;
    // Draws `t` at `cursor` along the text, `drop` below its line (canvas units).
    let put = |t: &str, cursor: i32, drop: i32, size: f64| -> Result<(), String> {
        let mut style = font(size).pos(Pos::new(HPos::Left, VPos::Center));
        let pos = if vertical {
            style = style.transform(FontTransform::Rotate270);
            (at.0 + drop, at.1 - cursor)
        } else {
            (at.0 + cursor, at.1 + drop)
        };
        area.draw(&Text::new(t.to_string(), pos, style)).map_err(|e| e.to_string())
    };
    for (run, sub) in rich_runs(text) {
        let size = if sub { size_pt * 0.72 } else { size_pt };
        // A subscript sits a quarter of an em lower.
        let drop = if sub { u(size_pt * 0.22) } else { 0 };
        for (piece, hatted) in hat_pieces(&run) {
            put(&piece, cursor, drop, size)?;
            let w = piece_width(&piece, size);
            if hatted {
                // U+02C6, the spacing circumflex, centred over the letter and lowered onto it.
                let hat = "\u{2c6}";
                let hw = piece_width(hat, size);
                put(hat, cursor + (w - hw) / 2, drop + u(size * 0.12), size)?;
            }
            cursor += w;
        }
    }
    Ok(())
}

/// `v` as `m×10ⁿ` to `digits` significant digits (`10ⁿ` for m = 1), plain below 10^4 and from
/// 0.01 up: how the figures' legends write numbers.
pub fn sci(v: f64, digits: usize) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    if (0.01..1e4).contains(&v.abs()) {
        let decimals = (digits as i32 - 1 - v.abs().log10().floor() as i32).max(0) as usize;
        return format!("{v:.decimals$}");
    }
    let mut k = v.abs().log10().floor() as i32;
    let mut m = v / 10f64.powi(k);
    let rounded = format!("{:.*}", digits.saturating_sub(1), m);
    if rounded.trim_start_matches('-').starts_with("10") {
        m /= 10.0;
        k += 1;
    }
    let mantissa = format!("{:.*}", digits.saturating_sub(1), m);
    format!("{mantissa}\u{d7}10{}", superscript(k))
}

/// `k` in superscript digits.
fn superscript(k: i32) -> String {
    k.to_string()
        .chars()
        .map(|c| match c {
            '-' => '\u{207B}',
            '1' => '\u{00B9}',
            '2' => '\u{00B2}',
            '3' => '\u{00B3}',
            d => char::from_u32(0x2070 + d.to_digit(10).unwrap_or(0)).unwrap_or(d),
        })
        .collect()
}

/// Registers the embedded font with plotters, once per process.
pub(crate) fn ensure_font() -> Result<(), ReportError> {
    static REGISTERED: OnceLock<Result<(), String>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            plotters::style::register_font(FONT_FAMILY, FontStyle::Normal, FONT_BYTES)
                .map_err(|_| "DejaVuSans.ttf is not a valid font".to_owned())
        })
        .clone()
        .map_err(|message| ReportError::Font { message })
}

/// A figure's drawable points: per series, runs of consecutive valid points
/// (a dropped point breaks the line rather than bridging over it).
struct Prepared {
    segments: Vec<Vec<Vec<(f64, f64)>>>,
    x_range: (f64, f64),
    y_range: (f64, f64),
}

fn prepare(fig: &Figure) -> Result<Prepared, ReportError> {
    if fig.series.is_empty() {
        return Err(ReportError::NoSeries { figure: fig.title.clone() });
    }
    let mut segments = Vec::with_capacity(fig.series.len());
    let (mut x_min, mut x_max) = (f64::INFINITY, f64::NEG_INFINITY);
    let (mut y_min, mut y_max) = (f64::INFINITY, f64::NEG_INFINITY);
    for s in &fig.series {
        if s.x.len() != s.y.len() {
            return Err(ReportError::SeriesLength {
                figure: fig.title.clone(),
                series: s.label.clone(),
                x_len: s.x.len(),
                y_len: s.y.len(),
            });
        }
        let mut runs: Vec<Vec<(f64, f64)>> = Vec::new();
        let mut current = Vec::new();
        for (&x, &y) in s.x.iter().zip(&s.y) {
            let ok = x.is_finite() && y.is_finite() && (!fig.log_y || y > 0.0);
            if ok {
                current.push((x, y));
                x_min = x_min.min(x);
                x_max = x_max.max(x);
                y_min = y_min.min(y);
                y_max = y_max.max(y);
            } else if !current.is_empty() {
                runs.push(std::mem::take(&mut current));
            }
        }
        if !current.is_empty() {
            runs.push(current);
        }
        segments.push(runs.into_iter().map(decimate).collect());
    }
    if x_min > x_max {
        return Err(ReportError::NoPlottableData { figure: fig.title.clone(), log_y: fig.log_y });
    }
    let y_range = if fig.log_y { log_range(y_min, y_max) } else { linear_range(y_min, y_max) };
    Ok(Prepared { segments, x_range: linear_range(x_min, x_max), y_range })
}

/// Most points a run keeps: twice the PNG's width in pixels.
const MAX_RUN_POINTS: usize = 2 * (COLUMN_WIDTH_PT * SCALE) as usize;

/// `run` thinned to about [`MAX_RUN_POINTS`]: in each of that many slices of consecutive
/// points, the first, the lowest and the highest (in order), so the drawn envelope is the
/// data's (a 30 s trial at 1 kHz is 30,000 points for 1,050 pixels).
fn decimate(run: Vec<(f64, f64)>) -> Vec<(f64, f64)> {
    let slices = MAX_RUN_POINTS / 3;
    if run.len() <= MAX_RUN_POINTS {
        return run;
    }
    let mut kept = Vec::with_capacity(3 * slices + 1);
    for k in 0..slices {
        let slice = &run[k * run.len() / slices..(k + 1) * run.len() / slices];
        let (lo, hi) = slice.iter().enumerate().fold((0, 0), |(lo, hi), (i, p)| {
            (if p.1 < slice[lo].1 { i } else { lo }, if p.1 > slice[hi].1 { i } else { hi })
        });
        let mut picks = [0, lo, hi];
        picks.sort_unstable();
        for (n, &i) in picks.iter().enumerate() {
            if n == 0 || i != picks[n - 1] {
                kept.push(slice[i]);
            }
        }
    }
    if let Some(&last) = run.last() {
        if kept.last() != Some(&last) {
            kept.push(last);
        }
    }
    kept
}

/// Data range plus a 3% margin on each side; a single value gets a unit-ish
/// window around it.
fn linear_range(lo: f64, hi: f64) -> (f64, f64) {
    let span = hi - lo;
    let pad = if span > 0.0 {
        span * 0.03
    } else if lo != 0.0 {
        lo.abs() * 0.05
    } else {
        1.0
    };
    let (a, b) = (lo - pad, hi + pad);
    if a.is_finite() && b.is_finite() && a < b {
        (a, b)
    } else {
        // Spans near f64::MAX overflow the margin: fall back to the raw range.
        (lo, if hi > lo { hi } else { lo + 1.0 })
    }
}

/// Positive data range with a small margin in log space ([`log_ticks`] labels any range).
fn log_range(lo: f64, hi: f64) -> (f64, f64) {
    let (l0, l1) = (lo.log10(), hi.log10());
    let pad = ((l1 - l0) * 0.04).max(0.02);
    let clamp = |e: f64| 10f64.powf(e.clamp(-300.0, 300.0));
    (clamp(l0 - pad), clamp(l1 + pad))
}

/// Tick labels for a linear axis over `lo..hi`: decimals follow the tick step,
/// scientific notation for very large or small magnitudes.
fn linear_label(lo: f64, hi: f64) -> impl Fn(&f64) -> String {
    let magnitude = lo.abs().max(hi.abs());
    let step = ((hi - lo) / 10.0).max(f64::MIN_POSITIVE);
    let scientific = !(1e-3..1e5).contains(&magnitude);
    let decimals = (-step.log10()).ceil().clamp(0.0, 12.0) as usize;
    let sci_digits = (magnitude / step).log10().ceil().clamp(0.0, 12.0) as usize;
    move |v: &f64| {
        let text = if *v == 0.0 || (v.abs() < step * 1e-6) {
            "0".to_owned()
        } else if scientific {
            tidy_scientific(&format!("{:.*e}", sci_digits, v))
        } else {
            tidy_fixed(&format!("{:.*}", decimals, v))
        };
        // A minus sign, not a hyphen.
        match text.strip_prefix('-') {
            Some(magnitude) => format!("\u{2212}{magnitude}"),
            None => text,
        }
    }
}

/// The ticks of a log axis over `lo..hi` (both > 0): the labelled ones, at 1, 2 and 5 times a
/// power of ten over at most 3.5 decades and at the powers of ten beyond (at every integer
/// multiple where fewer than two would be labelled), and the unlabelled ones, at every other
/// integer multiple of a power of ten in the range, for the grid. Every range gets labels,
/// below its first power of ten too.
fn log_ticks(lo: f64, hi: f64) -> (Vec<f64>, Vec<f64>) {
    let decades = (hi / lo).log10();
    let candidates = |mantissas: &[f64]| -> Vec<f64> {
        let (k0, k1) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
        (k0..=k1)
            .flat_map(|k| mantissas.iter().map(move |m| m * 10f64.powi(k)))
            .filter(|v| *v >= lo * (1.0 - 1e-9) && *v <= hi * (1.0 + 1e-9))
            .collect()
    };
    let all: Vec<f64> = candidates(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]);
    let mut major = candidates(if decades > 3.5 { &[1.0] } else { &[1.0, 2.0, 5.0] });
    if major.len() < 2 {
        major = all.clone();
    }
    let minor = all.into_iter().filter(|v| !major.iter().any(|m| (m - v).abs() <= 1e-9 * v)).collect();
    (major, minor)
}

/// Tick labels of a log axis with labelled ticks `ticks`: plain decimals when all lie in
/// `[0.001, 10^5)`, else `m×10ⁿ` (`10ⁿ` for m = 1) with superscript exponents.
fn log_tick_text(ticks: &[f64]) -> impl Fn(&f64) -> String {
    let plain = ticks.iter().all(|v| (1e-3..1e5).contains(v));
    move |v: &f64| {
        if !(*v > 0.0 && v.is_finite()) {
            return String::new();
        }
        if plain {
            let decimals = (3.0 - v.log10().floor()).clamp(0.0, 12.0) as usize;
            return tidy_fixed(&format!("{:.*}", decimals, v));
        }
        let mut k = v.log10().floor() as i32;
        let mut m = v / 10f64.powi(k);
        if m >= 9.999_999 {
            m /= 10.0;
            k += 1;
        }
        let exponent = superscript(k);
        let mantissa = tidy_fixed(&format!("{m:.2}"));
        if mantissa == "1" {
            format!("10{exponent}")
        } else {
            format!("{mantissa}\u{00D7}10{exponent}")
        }
    }
}

/// `"1.2500"` -> `"1.25"`, `"3.000"` -> `"3"`, `"-0"` -> `"0"`.
fn tidy_fixed(s: &str) -> String {
    let t = if s.contains('.') { s.trim_end_matches('0').trim_end_matches('.') } else { s };
    if t == "-0" {
        "0".to_owned()
    } else {
        t.to_owned()
    }
}

/// `"1.500e-4"` -> `"1.5e-4"`, `"1.000e3"` -> `"1e3"`.
fn tidy_scientific(s: &str) -> String {
    match s.split_once('e') {
        Some((mantissa, exp)) => format!("{}e{}", tidy_fixed(mantissa), exp),
        None => s.to_owned(),
    }
}

/// Width of `text` (with its subscripts) at `size_pt`, canvas units (measured with the
/// embedded font, the same on every backend).
fn text_width(text: &str, size_pt: f64) -> i32 {
    rich_runs(text)
        .iter()
        .map(|(t, sub)| {
            let size = if *sub { size_pt * 0.72 } else { size_pt };
            hat_pieces(t).iter().map(|(p, _)| piece_width(p, size)).sum::<i32>()
        })
        .sum()
}

/// A legend entry: its series' label and style.
struct Entry<'a> {
    label: &'a str,
    style: LineStyle,
}

/// Each series' style: data series take the palette in order, references are black dashes.
fn styles(fig: &Figure) -> Vec<LineStyle> {
    let mut k = 0;
    fig.series
        .iter()
        .map(|s| match s.role {
            Role::Reference => LineStyle::reference(),
            Role::Data => {
                k += 1;
                LineStyle::data(k - 1)
            }
        })
        .collect()
}

/// Legend geometry, canvas units: the sample line's length, the gap after it, between entries.
const SAMPLE_PT: f64 = 14.0;
const SAMPLE_GAP_PT: f64 = 3.0;
const ENTRY_GAP_PT: f64 = 9.0;
const LEGEND_ROW_PT: f64 = 10.5;

/// The legend's rows within `width` canvas units: per row, each entry's x offset and index.
fn legend_rows(entries: &[Entry<'_>], width: i32) -> Vec<Vec<(i32, usize)>> {
    let mut rows: Vec<Vec<(i32, usize)>> = Vec::new();
    let mut x = 0;
    for (i, e) in entries.iter().enumerate() {
        let w = u(SAMPLE_PT + SAMPLE_GAP_PT) + text_width(e.label, TICK_PT);
        if rows.is_empty() || (x > 0 && x + w > width) {
            rows.push(Vec::new());
            x = 0;
        }
        if let Some(row) = rows.last_mut() {
            row.push((x, i));
        }
        x += w + u(ENTRY_GAP_PT);
    }
    rows
}

/// Space on either side of a title or legend row, pt.
const SIDE_PT: f64 = 6.0;
/// Height of a title line, pt.
const TITLE_LINE_PT: f64 = LABEL_PT * 1.3;

/// `text` broken at spaces into lines of at most `width` canvas units at `size_pt` (a word
/// longer than a line has a line of its own).
fn wrap(text: &str, width: i32, size_pt: f64) -> Vec<String> {
    let mut lines: Vec<String> = Vec::new();
    for word in text.split(' ') {
        match lines.last_mut() {
            Some(line) if text_width(&format!("{line} {word}"), size_pt) <= width => {
                line.push(' ');
                line.push_str(word);
            }
            _ => lines.push(word.to_string()),
        }
    }
    lines
}

/// A panel's layout: its title's lines and legend's rows above the chart.
struct PanelLayout {
    title: Vec<String>,
    rows: Vec<Vec<(i32, usize)>>,
}

impl PanelLayout {
    fn new(fig: &Figure, entries: &[Entry<'_>], width: i32) -> Self {
        let inner = width - u(2.0 * SIDE_PT);
        let title = if fig.title.is_empty() { Vec::new() } else { wrap(&fig.title, inner, LABEL_PT) };
        Self { title, rows: legend_rows(entries, inner) }
    }

    /// Height of the title, canvas units.
    fn title_h(&self) -> i32 {
        if self.title.is_empty() {
            0
        } else {
            self.title.len() as i32 * u(TITLE_LINE_PT) + u(2.0)
        }
    }

    fn legend_h(&self) -> i32 {
        if self.rows.is_empty() {
            0
        } else {
            self.rows.len() as i32 * u(LEGEND_ROW_PT) + u(2.0)
        }
    }

    /// The panel's whole height, canvas units.
    fn height(&self) -> i32 {
        u(PANEL_HEIGHT_PT) + self.title_h() + self.legend_h()
    }
}

fn entries<'a>(fig: &'a Figure, styles: &[LineStyle]) -> Vec<Entry<'a>> {
    fig.series
        .iter()
        .zip(styles)
        .filter(|(s, _)| !s.label.is_empty())
        .map(|(s, st)| Entry { label: s.label.as_str(), style: *st })
        .collect()
}

/// Draws `marker` centred at `at` (in `area`'s coordinates).
fn draw_marker_at<DB: DrawingBackend, CT: CoordTranslate>(
    area: &DrawingArea<DB, CT>,
    marker: Marker,
    at: CT::From,
    colour: RGBColor,
) -> Result<(), String> {
    let r = u(MARKER_PT);
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let fill = colour.filled();
    let stroke = colour.stroke_width(u(0.6).max(1) as u32);
    let at = EmptyElement::at(at);
    match marker {
        Marker::Circle => area.draw(&(at + Circle::new((0, 0), r, fill))).map_err(err),
        Marker::Square => area.draw(&(at + Rectangle::new([(-r, -r), (r, r)], fill))).map_err(err),
        Marker::TriangleUp => {
            area.draw(&(at + Polygon::new(vec![(0, -r - r / 3), (-r, r * 2 / 3), (r, r * 2 / 3)], fill))).map_err(err)
        }
        Marker::TriangleDown => {
            area.draw(&(at + Polygon::new(vec![(0, r + r / 3), (-r, -r * 2 / 3), (r, -r * 2 / 3)], fill))).map_err(err)
        }
        Marker::Diamond => {
            let d = r + r / 4;
            area.draw(&(at + Polygon::new(vec![(0, -d), (d, 0), (0, d), (-d, 0)], fill))).map_err(err)
        }
        Marker::Cross => area
            .draw(
                &(at + PathElement::new(vec![(-r, -r), (r, r)], stroke)
                    + PathElement::new(vec![(-r, r), (r, -r)], stroke)),
            )
            .map_err(err),
        Marker::Plus => area
            .draw(
                &(at + PathElement::new(vec![(-r, 0), (r, 0)], stroke)
                    + PathElement::new(vec![(0, -r), (0, r)], stroke)),
            )
            .map_err(err),
    }
}

/// Draws the polyline `points` (in `area`'s coordinates) in `style`'s colour, width and dashes.
fn draw_line_in<DB: DrawingBackend, CT: CoordTranslate>(
    area: &DrawingArea<DB, CT>,
    points: Vec<CT::From>,
    style: &LineStyle,
) -> Result<(), String>
where
    CT::From: Clone,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let stroke = style.colour.stroke_width(u(style.width_pt).max(1) as u32);
    match style.dash {
        None => area.draw(&PathElement::new(points, stroke)).map_err(err),
        Some((dash, gap)) => {
            area.draw(&plotters::element::DashedPathElement::new(points, u(dash), u(gap), stroke)).map_err(err)
        }
    }
}

/// Draws one figure onto `area` (its panel): title, the legend above the chart, the chart with
/// its ticks, grid, axis names and lines. Generic over the backend and the y coordinate.
fn draw_panel<DB, Y>(
    area: &DrawingArea<DB, Shift>,
    fig: &Figure,
    prep: &Prepared,
    y_coord: Y,
    y_fmt: &dyn Fn(&f64) -> String,
    y_tick_labels: &[String],
) -> Result<(), String>
where
    DB: DrawingBackend,
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    area.fill(&WHITE).map_err(err)?;
    let (w, _) = area.dim_in_pixel();
    let w = w as i32;
    let styles = styles(fig);
    let entries = entries(fig, &styles);
    let layout = PanelLayout::new(fig, &entries, w);
    for (k, line) in layout.title.iter().enumerate() {
        let y = u(1.0) + k as i32 * u(TITLE_LINE_PT) + u(TITLE_LINE_PT) / 2;
        draw_rich(area, line, (w / 2, y), LABEL_PT, Place::Centre, false)?;
    }
    let legend_top = layout.title_h();
    let (_, below) = area.split_vertically(legend_top + layout.legend_h());

    let (x0, x1) = prep.x_range;
    let x_fmt = linear_label(x0, x1);
    let x_coord: RangedCoordf64 = (x0..x1).into();
    let widest_tick = y_tick_labels.iter().map(|l| text_width(l, TICK_PT)).max().unwrap_or(0);
    let y_area = widest_tick + u(LABEL_PT * 1.3 + 5.0);
    let x_area = u(TICK_PT * 1.25 + LABEL_PT * 1.5 + 2.0);
    let mut chart = ChartBuilder::on(&below)
        .margin_top(u(3.0))
        .margin_right(u(7.0))
        .x_label_area_size(x_area)
        .y_label_area_size(y_area)
        .build_cartesian_2d(x_coord, y_coord)
        .map_err(err)?;
    chart
        .configure_mesh()
        .label_style(font(TICK_PT))
        .x_label_formatter(&x_fmt)
        .y_label_formatter(y_fmt)
        .x_labels(7)
        .y_labels(7)
        .x_max_light_lines(1)
        .y_max_light_lines(if fig.log_y { 0 } else { 1 })
        .set_all_tick_mark_size(u(2.0))
        .light_line_style(ShapeStyle { color: RGBColor(238, 238, 238).to_rgba(), filled: false, stroke_width: 1 })
        .bold_line_style(ShapeStyle {
            color: RGBColor(215, 215, 215).to_rgba(),
            filled: false,
            stroke_width: u(0.3).max(1) as u32,
        })
        .axis_style(ShapeStyle { color: BLACK.to_rgba(), filled: false, stroke_width: u(0.5).max(1) as u32 })
        .draw()
        .map_err(err)?;

    // Data first, in order; references over them. Markers sit evenly along each run.
    let order = (0..fig.series.len())
        .filter(|&i| fig.series[i].role == Role::Data)
        .chain((0..fig.series.len()).filter(|&i| fig.series[i].role == Role::Reference));
    let plot = chart.plotting_area();
    for i in order {
        let style = &styles[i];
        for run in &prep.segments[i] {
            if run.len() == 1 {
                draw_marker_at(plot, style.marker.unwrap_or(Marker::Circle), run[0], style.colour)?;
                continue;
            }
            draw_line_in(plot, run.clone(), style)?;
            if let Some(marker) = style.marker {
                // Staggered by series, so markers of lines that coincide do not hide each other.
                let step = (run.len() / MARKERS_PER_LINE).max(1);
                let first = (step * (i % 4 + 1)) / 5;
                for p in run.iter().skip(first).step_by(step) {
                    draw_marker_at(plot, marker, *p, style.colour)?;
                }
            }
        }
    }

    // Axis names (drawn here: they may carry subscripts), then the legend above the chart.
    let (px, py) = plot.get_pixel_range();
    let (ox, oy) = {
        let (ax, ay) = area.get_pixel_range();
        (ax.start, ay.start)
    };
    let (_, h) = area.dim_in_pixel();
    let h = h as i32;
    let x_mid = (px.start + px.end) / 2 - ox;
    let y_mid = (py.start + py.end) / 2 - oy;
    draw_rich(area, &fig.x_label, (x_mid, h - u(LABEL_PT * 0.7)), LABEL_PT, Place::Centre, false)?;
    draw_rich(area, &fig.y_label, (u(LABEL_PT * 0.75), y_mid), LABEL_PT, Place::Centre, true)?;
    let left = u(SIDE_PT);
    for (r, row) in layout.rows.iter().enumerate() {
        let y = legend_top + r as i32 * u(LEGEND_ROW_PT) + u(LEGEND_ROW_PT) / 2;
        for &(x, k) in row {
            let e = &entries[k];
            let x = left + x;
            draw_line_in(area, vec![(x, y), (x + u(SAMPLE_PT), y)], &e.style)?;
            if let Some(m) = e.style.marker {
                draw_marker_at(area, m, (x + u(SAMPLE_PT) / 2, y), e.style.colour)?;
            }
            draw_rich(area, e.label, (x + u(SAMPLE_PT + SAMPLE_GAP_PT), y), TICK_PT, Place::Left, false)?;
        }
    }
    Ok(())
}

/// Draws a figure with its y scale onto its panel.
fn draw_scaled<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, fig: &Figure, prep: &Prepared) -> Result<(), String> {
    let (y0, y1) = prep.y_range;
    if fig.log_y {
        let (major, minor) = log_ticks(y0, y1);
        let fmt = log_tick_text(&major);
        let labels: Vec<String> = major.iter().map(&fmt).collect();
        let y = (y0..y1).log_scale().with_key_points(major).with_light_points(minor);
        draw_panel(area, fig, prep, y, &fmt, &labels)
    } else {
        let fmt = linear_label(y0, y1);
        let labels: Vec<String> = (0..=10).map(|k| fmt(&(y0 + (y1 - y0) * f64::from(k) / 10.0))).collect();
        let y: RangedCoordf64 = (y0..y1).into();
        draw_panel(area, fig, prep, y, &fmt, &labels)
    }
}

/// The file formats a figure is written in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// 300 dpi bitmap.
    Png,
    /// Vector, sized in pt (one paper column wide), text as text.
    Svg,
    /// Vector, the SVG converted with its text embedded (the font subset).
    Pdf,
}

impl Format {
    /// The file extension.
    pub fn extension(self) -> &'static str {
        match self {
            Format::Png => "png",
            Format::Svg => "svg",
            Format::Pdf => "pdf",
        }
    }
}

/// Writes `<dir>/<stem>.png` and `<dir>/<stem>.svg` (one column wide: [`COLUMN_WIDTH_PT`]; the
/// PNG at [`PNG_DPI`]).
///
/// `dir` is created if needed; each file is written atomically. Non-finite
/// points are dropped (breaking the line there), and with `log_y` so are
/// points with `y <= 0`. Errors if the figure has no series, a series' `x`
/// and `y` differ in length, or no point is left to draw.
pub fn render(fig: &Figure, dir: &Path, stem: &str) -> Result<(), ReportError> {
    render_panels(std::slice::from_ref(fig), dir, stem, &[Format::Png, Format::Svg]).map(|_| ())
}

/// Figures prepared for drawing, stacked top to bottom on one canvas.
struct Stack<'a> {
    title: String,
    panels: Vec<(&'a Figure, Prepared, i32)>,
}

impl Stack<'_> {
    fn size(&self) -> (u32, u32) {
        (u(COLUMN_WIDTH_PT) as u32, self.panels.iter().map(|p| p.2).sum::<i32>().max(1) as u32)
    }
}

impl Drawing for Stack<'_> {
    fn title(&self) -> &str {
        &self.title
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let mut rest = root.clone();
        for (fig, prep, h) in &self.panels {
            let (panel, below) = rest.split_vertically(*h);
            draw_scaled(&panel, fig, prep)?;
            rest = below;
        }
        // Once, at the end: an SVG is closed by its first `present`.
        root.present().map_err(|e| e.to_string())
    }
}

/// Writes `figs` as panels stacked top to bottom, one column wide, to `<dir>/<stem>.<ext>` in
/// each of `formats`, as [`render`] does one figure; returns the file names written.
pub fn render_panels(figs: &[Figure], dir: &Path, stem: &str, formats: &[Format]) -> Result<Vec<String>, ReportError> {
    ensure_font()?;
    let panels = figs
        .iter()
        .map(|f| {
            let prep = prepare(f)?;
            let styles = styles(f);
            let h = PanelLayout::new(f, &entries(f, &styles), u(COLUMN_WIDTH_PT)).height();
            Ok((f, prep, h))
        })
        .collect::<Result<Vec<_>, ReportError>>()?;
    if panels.is_empty() {
        return Err(ReportError::NoSeries { figure: stem.into() });
    }
    let title = figs.iter().map(|f| plain_text(&f.title)).collect::<Vec<_>>().join(" / ");
    let stack = Stack { title, panels };
    let size = stack.size();
    write_formats(&stack, dir, stem, size, formats)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_log_range_gets_labelled_ticks_below_its_first_power_of_ten_too() {
        // The floor of E near 4e-4 with a first trial near 0.1: labels below 1e-3.
        let (major, minor) = log_ticks(3.6e-4, 0.12);
        assert_eq!(major.first().copied(), Some(5e-4));
        assert!(major.iter().any(|v| (v - 1e-3).abs() < 1e-12) && major.len() >= 6, "{major:?}");
        assert!(minor.iter().any(|v| (v - 4e-4).abs() < 1e-12), "{minor:?}");
        for (lo, hi) in [(2.0, 8.0), (0.2, 0.3), (5.0, 50.0), (1e-9, 1e-2), (6.9, 7.1)] {
            let (major, _) = log_ticks(lo, hi);
            assert!(major.len() >= 2 || (hi / lo) < 1.2, "{lo}..{hi}: {major:?}");
            assert!(major.iter().all(|v| *v >= lo * 0.999 && *v <= hi * 1.001), "{lo}..{hi}: {major:?}");
        }
        // Wide ranges: powers of ten only.
        let (major, _) = log_ticks(1e-9, 1e-2);
        assert_eq!(major.len(), 8);
    }

    #[test]
    fn log_tick_labels_are_decimals_or_powers_of_ten() {
        let f = log_tick_text(&[1e-3, 2e-3, 5e-3, 1e-2]);
        assert_eq!([1e-3, 2e-3, 0.009999999999999998].map(|v| f(&v)), ["0.001", "0.002", "0.01"]);
        let f = log_tick_text(&[5e-4, 1e-3]);
        assert_eq!(
            [5e-4, 1e-3, 2e-5].map(|v| f(&v)),
            ["5\u{d7}10\u{207b}\u{2074}", "10\u{207b}\u{b3}", "2\u{d7}10\u{207b}\u{2075}"]
        );
        assert_eq!(f(&1e6), "10\u{2076}");
    }

    #[test]
    fn linear_range_handles_degenerate_spans() {
        assert_eq!(linear_range(0.0, 0.0), (-1.0, 1.0));
        let (a, b) = linear_range(3.0, 3.0);
        assert!(a < 3.0 && b > 3.0);
        let (a, b) = linear_range(0.0, 10.0);
        assert!(a < 0.0 && b > 10.0 && b - a < 11.0);
        let (a, b) = linear_range(-f64::MAX, f64::MAX);
        assert!(a.is_finite() && b.is_finite() && a < b);
    }

    #[test]
    fn tick_labels_are_short() {
        let f = linear_label(0.0, 1.0);
        assert_eq!(f(&0.30000000000000004), "0.3");
        assert_eq!(f(&-1e-17), "0");
        let f = linear_label(0.0, 2e-6);
        assert_eq!(f(&1.5e-6), "1.5e-6");
        let f = linear_label(0.0, 5000.0);
        assert_eq!(f(&2500.0), "2500");
        assert_eq!(linear_label(-1.0, 1.0)(&-0.5), "\u{2212}0.5");
    }

    #[test]
    fn long_runs_keep_their_envelope() {
        let run: Vec<(f64, f64)> = (0..30_000).map(|i| (f64::from(i), (f64::from(i) * 0.01).sin())).collect();
        let kept = decimate(run.clone());
        assert!(kept.len() <= MAX_RUN_POINTS + 1 && kept.len() > MAX_RUN_POINTS / 2, "{}", kept.len());
        assert!(kept.windows(2).all(|w| w[0].0 < w[1].0));
        let extreme = |r: &[(f64, f64)]| r.iter().fold((f64::MAX, f64::MIN), |a, p| (a.0.min(p.1), a.1.max(p.1)));
        assert_eq!(extreme(&kept), extreme(&run));
        assert_eq!((kept[0], *kept.last().unwrap()), (run[0], *run.last().unwrap()));
        assert_eq!(decimate(run[..100].to_vec()), run[..100]);
    }

    #[test]
    fn numbers_and_hats_are_written_as_in_print() {
        assert_eq!(sci(3.75e-3, 3), "3.75\u{d7}10\u{207b}\u{b3}");
        assert_eq!(sci(0.439, 3), "0.439");
        assert_eq!(sci(9.999e-5, 2), "1.0\u{d7}10\u{207b}\u{2074}");
        assert_eq!(hat_pieces("q\u{302} \u{2212} q"), [("q".to_string(), true), (" \u{2212} q".to_string(), false)]);
    }

    #[test]
    fn subscripts_are_runs_of_their_own() {
        assert_eq!(
            rich_runs("r \u{2212} r_{ff} (rad)"),
            [("r \u{2212} r".to_string(), false), ("ff".to_string(), true), (" (rad)".to_string(), false)]
        );
        assert_eq!(rich_runs("d_{0}"), [("d".to_string(), false), ("0".to_string(), true)]);
        assert_eq!(plain_text("q\u{302}_{1}(t)"), "q\u{302}1(t)");
        assert_eq!(rich_runs("a_{b"), [("a".to_string(), false), ("b".to_string(), true)]);
    }
}
