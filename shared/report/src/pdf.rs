//! A plotters backend that writes one-page PDFs: vector paths, and text in the embedded DejaVu
//! Sans (subset to the glyphs drawn, as a CIDFontType2 with Identity-H encoding and a ToUnicode
//! map, so that the text is searchable and copies as Unicode), as journals ask of figures.
//!
//! Drawing is in canvas units, y down, at [`crate::plot::SCALE`] units per pt; one transform maps
//! them to the page's pt (y up). Text is placed as plotters' SVG backend places it, the SVG of
//! the same drawing being the other vector format written: the em is the style's size / 1.24,
//! anchored at the start, middle or end of its advance, with its baseline 0.76 em below the
//! anchor (top), 0.25 em below it (centre) or 0.25 em above it (bottom), and turned about the
//! anchor by the style's rotation. The output depends only on what is drawn (no dates), so a
//! figure is the same file byte for byte each time it is drawn.

use std::collections::BTreeMap;

use pdf_writer::types::{CidFontType, FontFlags, LineCapStyle, LineJoinStyle, SystemInfo, UnicodeCmap};
use pdf_writer::{Content, Filter, Finish, Name, Pdf, Rect, Ref, Str};
use plotters::prelude::{DrawingBackend, FontTransform};
use plotters_backend::text_anchor::{HPos, VPos};
use plotters_backend::{BackendColor, BackendCoord, BackendStyle, BackendTextStyle, DrawingErrorKind};

/// What can go wrong drawing a PDF: the embedded font cannot be read or subset.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct PdfError(String);

/// A drawing surface of `size` canvas units that writes its PDF into `out` on `present`.
pub(crate) struct PdfBackend<'a> {
    out: &'a mut Vec<u8>,
    size: (u32, u32),
    /// Canvas units per pt.
    scale: f64,
    font: ttf_parser::Face<'static>,
    font_bytes: &'static [u8],
    content: Content,
    /// Glyph id -> the character it was drawn for (the ToUnicode map) and its advance (font units).
    glyphs: BTreeMap<u16, (char, u16)>,
    /// Opacity -> the graphics state's resource name.
    alphas: BTreeMap<u16, String>,
    stroke: Option<([u8; 3], u16, u32)>,
    fill: Option<([u8; 3], u16)>,
    presented: bool,
}

impl std::fmt::Debug for PdfBackend<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PdfBackend").field("size", &self.size).field("glyphs", &self.glyphs.len()).finish()
    }
}

/// Opacity in thousandths (the key of its graphics state).
fn milli(alpha: f64) -> u16 {
    (alpha.clamp(0.0, 1.0) * 1000.0).round() as u16
}

impl<'a> PdfBackend<'a> {
    /// A page of `size` canvas units at `scale` units per pt, with text in `font_bytes` (a
    /// TrueType font).
    pub(crate) fn new(
        out: &'a mut Vec<u8>,
        size: (u32, u32),
        scale: f64,
        font_bytes: &'static [u8],
    ) -> Result<Self, PdfError> {
        let font = ttf_parser::Face::parse(font_bytes, 0).map_err(|e| PdfError(format!("the figure font: {e}")))?;
        let mut content = Content::new();
        // Canvas units (y down) to pt (y up).
        let s = (1.0 / scale) as f32;
        content.transform([s, 0.0, 0.0, -s, 0.0, (f64::from(size.1) / scale) as f32]);
        content.set_line_cap(LineCapStyle::ButtCap);
        // SVG's defaults, so that the PDF draws lines as the SVG does (PDF's own miter limit, 10,
        // makes spikes of a noisy trace's sharp turns).
        content.set_line_join(LineJoinStyle::MiterJoin);
        content.set_miter_limit(4.0);
        Ok(Self {
            out,
            size,
            scale,
            font,
            font_bytes,
            content,
            glyphs: BTreeMap::new(),
            alphas: BTreeMap::new(),
            stroke: None,
            fill: None,
            presented: false,
        })
    }

    fn alpha_name(&mut self, alpha: u16) -> String {
        let next = self.alphas.len();
        self.alphas.entry(alpha).or_insert_with(|| format!("A{next}")).clone()
    }

    /// Sets the stroke colour, opacity and width (what is already set is not written again).
    fn set_stroke(&mut self, color: BackendColor, width: u32) {
        let key = (color.rgb.into(), milli(color.alpha), width);
        if self.stroke == Some(key) {
            return;
        }
        let (r, g, b) = color.rgb;
        self.content.set_stroke_rgb(f32::from(r) / 255.0, f32::from(g) / 255.0, f32::from(b) / 255.0);
        self.content.set_line_width(width.max(1) as f32);
        let name = self.alpha_name(key.1);
        self.content.set_parameters(Name(name.as_bytes()));
        // A graphics state sets both opacities: the fill's is set again when next needed.
        self.fill = None;
        self.stroke = Some(key);
    }

    fn set_fill(&mut self, color: BackendColor) {
        let key = (color.rgb.into(), milli(color.alpha));
        if self.fill == Some(key) {
            return;
        }
        let (r, g, b) = color.rgb;
        self.content.set_fill_rgb(f32::from(r) / 255.0, f32::from(g) / 255.0, f32::from(b) / 255.0);
        let name = self.alpha_name(key.1);
        self.content.set_parameters(Name(name.as_bytes()));
        self.stroke = None;
        self.fill = Some(key);
    }

    /// Sets the fill (`fill`) or the stroke of `style` for the path that follows.
    fn paint<S: BackendStyle>(&mut self, style: &S, fill: bool) {
        if fill {
            self.set_fill(style.color());
        } else {
            self.set_stroke(style.color(), style.stroke_width());
        }
    }

    /// Fills (`fill`) or strokes the path drawn since the last paint.
    fn finish_path(&mut self, fill: bool) {
        if fill {
            self.content.fill_nonzero();
        } else {
            self.content.stroke();
        }
    }

    /// Moves to the first of `points` and draws lines through the rest; false (nothing drawn)
    /// when there are none.
    fn polyline(&mut self, points: impl IntoIterator<Item = BackendCoord>) -> bool {
        let mut points = points.into_iter();
        let Some(first) = points.next() else { return false };
        self.content.move_to(first.0 as f32, first.1 as f32);
        for p in points {
            self.content.line_to(p.0 as f32, p.1 as f32);
        }
        true
    }

    /// Advance of `c`'s glyph in font units, and its id (0, the missing glyph, for a character
    /// the font lacks).
    fn glyph(&self, c: char) -> (u16, u16) {
        let id = self.font.glyph_index(c).unwrap_or(ttf_parser::GlyphId(0));
        (id.0, self.font.glyph_hor_advance(id).unwrap_or(0))
    }

    fn write_pdf(&mut self) -> Result<(), PdfError> {
        let (catalog, pages, page, contents, font, cid_font, descriptor, font_file, to_unicode) = (
            Ref::new(1),
            Ref::new(2),
            Ref::new(3),
            Ref::new(4),
            Ref::new(5),
            Ref::new(6),
            Ref::new(7),
            Ref::new(8),
            Ref::new(9),
        );
        let mut pdf = Pdf::new();
        pdf.catalog(catalog).pages(pages);
        pdf.pages(pages).kids([page]).count(1);
        let (w_pt, h_pt) = ((f64::from(self.size.0) / self.scale) as f32, (f64::from(self.size.1) / self.scale) as f32);
        let mut p = pdf.page(page);
        p.media_box(Rect::new(0.0, 0.0, w_pt, h_pt)).parent(pages).contents(contents);
        let mut resources = p.resources();
        resources.fonts().pair(Name(b"F0"), font);
        let mut states = resources.ext_g_states();
        let mut alpha_refs = Vec::new();
        for (i, (alpha, name)) in self.alphas.iter().enumerate() {
            let id = Ref::new(10 + i as i32);
            states.pair(Name(name.as_bytes()), id);
            alpha_refs.push((id, *alpha));
        }
        states.finish();
        resources.finish();
        p.finish();
        for (id, alpha) in alpha_refs {
            let a = f32::from(alpha) / 1000.0;
            pdf.ext_graphics(id).stroking_alpha(a).non_stroking_alpha(a);
        }
        let content = std::mem::replace(&mut self.content, Content::new()).finish();
        pdf.stream(contents, &deflate(&content)).filter(Filter::FlateDecode);

        // The font: its name gets a subset tag made from the glyphs it holds.
        let mut ids: Vec<u16> = vec![0];
        ids.extend(self.glyphs.keys().copied().filter(|&g| g != 0));
        let tag = subset_tag(&ids);
        let base = format!("{tag}+DejaVuSans");
        let upem = f32::from(self.font.units_per_em());
        let to_pdf = |v: i16| f32::from(v) * 1000.0 / upem;
        pdf.type0_font(font)
            .base_font(Name(base.as_bytes()))
            .encoding_predefined(Name(b"Identity-H"))
            .descendant_font(cid_font)
            .to_unicode(to_unicode);
        let system_info = SystemInfo { registry: Str(b"Adobe"), ordering: Str(b"Identity"), supplement: 0 };
        let mut cid = pdf.cid_font(cid_font);
        cid.subtype(CidFontType::Type2)
            .base_font(Name(base.as_bytes()))
            .system_info(system_info)
            .font_descriptor(descriptor)
            .cid_to_gid_map_predefined(Name(b"Identity"))
            .default_width(0.0);
        {
            let mut widths = cid.widths();
            for (&id, &(_, advance)) in &self.glyphs {
                widths.consecutive(id, [f32::from(advance) * 1000.0 / upem]);
            }
        }
        cid.finish();
        let bbox = self.font.global_bounding_box();
        pdf.font_descriptor(descriptor)
            .name(Name(base.as_bytes()))
            .flags(FontFlags::SYMBOLIC)
            .bbox(Rect::new(to_pdf(bbox.x_min), to_pdf(bbox.y_min), to_pdf(bbox.x_max), to_pdf(bbox.y_max)))
            .italic_angle(0.0)
            .ascent(to_pdf(self.font.ascender()))
            .descent(to_pdf(self.font.descender()))
            .cap_height(to_pdf(self.font.capital_height().unwrap_or(self.font.ascender())))
            .stem_v(80.0)
            .font_file2(font_file);
        let subset = subsetter::subset(self.font_bytes, 0, subsetter::Profile::pdf(&ids))
            .map_err(|e| PdfError(format!("subsetting the figure font: {e:?}")))?;
        pdf.stream(font_file, &deflate(&subset)).filter(Filter::FlateDecode);
        let mut cmap = UnicodeCmap::new(Name(b"Custom"), system_info);
        for (&id, &(c, _)) in &self.glyphs {
            cmap.pair(id, c);
        }
        pdf.cmap(to_unicode, &cmap.finish());
        *self.out = pdf.finish();
        Ok(())
    }
}

fn deflate(data: &[u8]) -> Vec<u8> {
    miniz_oxide::deflate::compress_to_vec_zlib(data, 6)
}

/// Six capital letters from the subset's glyph ids (their FNV-1a hash), as PDF names a subset
/// font.
fn subset_tag(ids: &[u16]) -> String {
    let bytes: Vec<u8> = ids.iter().flat_map(|id| id.to_be_bytes()).collect();
    let h = pliant_msgs::fnv1a64(&bytes);
    (0..6).map(|i| char::from(b'A' + ((h >> (i * 8)) % 26) as u8)).collect()
}

fn err(e: PdfError) -> DrawingErrorKind<PdfError> {
    DrawingErrorKind::DrawingError(e)
}

impl DrawingBackend for PdfBackend<'_> {
    type ErrorType = PdfError;

    fn get_size(&self) -> (u32, u32) {
        self.size
    }

    fn ensure_prepared(&mut self) -> Result<(), DrawingErrorKind<PdfError>> {
        Ok(())
    }

    fn present(&mut self) -> Result<(), DrawingErrorKind<PdfError>> {
        if !self.presented {
            self.presented = true;
            self.write_pdf().map_err(err)?;
        }
        Ok(())
    }

    fn draw_pixel(&mut self, point: BackendCoord, color: BackendColor) -> Result<(), DrawingErrorKind<PdfError>> {
        if color.alpha == 0.0 {
            return Ok(());
        }
        self.set_fill(color);
        self.content.rect(point.0 as f32, point.1 as f32, 1.0, 1.0).fill_nonzero();
        Ok(())
    }

    fn draw_line<S: BackendStyle>(
        &mut self,
        from: BackendCoord,
        to: BackendCoord,
        style: &S,
    ) -> Result<(), DrawingErrorKind<PdfError>> {
        if style.color().alpha == 0.0 {
            return Ok(());
        }
        self.set_stroke(style.color(), style.stroke_width());
        self.content.move_to(from.0 as f32, from.1 as f32).line_to(to.0 as f32, to.1 as f32).stroke();
        Ok(())
    }

    fn draw_rect<S: BackendStyle>(
        &mut self,
        upper_left: BackendCoord,
        bottom_right: BackendCoord,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<PdfError>> {
        if style.color().alpha == 0.0 {
            return Ok(());
        }
        let (x, y) = (upper_left.0 as f32, upper_left.1 as f32);
        let (w, h) = ((bottom_right.0 - upper_left.0) as f32, (bottom_right.1 - upper_left.1) as f32);
        self.paint(style, fill);
        self.content.rect(x, y, w, h);
        self.finish_path(fill);
        Ok(())
    }

    fn draw_path<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        path: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<PdfError>> {
        if style.color().alpha == 0.0 {
            return Ok(());
        }
        self.paint(style, false);
        if self.polyline(path) {
            self.finish_path(false);
        }
        Ok(())
    }

    fn draw_circle<S: BackendStyle>(
        &mut self,
        center: BackendCoord,
        radius: u32,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<PdfError>> {
        if style.color().alpha == 0.0 {
            return Ok(());
        }
        let (cx, cy, r) = (center.0 as f32, center.1 as f32, radius as f32);
        // Four cubic arcs (the control points' distance that keeps a quarter circle within 0.03 %).
        let k = 0.552_284_8 * r;
        self.paint(style, fill);
        self.content
            .move_to(cx + r, cy)
            .cubic_to(cx + r, cy + k, cx + k, cy + r, cx, cy + r)
            .cubic_to(cx - k, cy + r, cx - r, cy + k, cx - r, cy)
            .cubic_to(cx - r, cy - k, cx - k, cy - r, cx, cy - r)
            .cubic_to(cx + k, cy - r, cx + r, cy - k, cx + r, cy)
            .close_path();
        self.finish_path(fill);
        Ok(())
    }

    fn fill_polygon<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        vert: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<PdfError>> {
        if style.color().alpha == 0.0 {
            return Ok(());
        }
        self.paint(style, true);
        if self.polyline(vert) {
            self.content.close_path();
            self.finish_path(true);
        }
        Ok(())
    }

    fn draw_text<T: BackendTextStyle>(
        &mut self,
        text: &str,
        style: &T,
        pos: BackendCoord,
    ) -> Result<(), DrawingErrorKind<PdfError>> {
        let color = style.color();
        if color.alpha == 0.0 || text.is_empty() {
            return Ok(());
        }
        let em = style.size() / 1.24;
        let upem = f64::from(self.font.units_per_em());
        let mut encoded = Vec::with_capacity(2 * text.len());
        let mut advance = 0.0;
        for c in text.chars() {
            let (id, adv) = self.glyph(c);
            self.glyphs.entry(id).or_insert((c, adv));
            encoded.extend_from_slice(&id.to_be_bytes());
            advance += f64::from(adv) / upem * em;
        }
        let dx = match style.anchor().h_pos {
            HPos::Left => 0.0,
            HPos::Center => -advance / 2.0,
            HPos::Right => -advance,
        };
        let dy = match style.anchor().v_pos {
            VPos::Top => 0.76 * em,
            VPos::Center => 0.25 * em,
            VPos::Bottom => -0.25 * em,
        };
        // Clockwise on the page (y down), as plotters turns text.
        let (sin, cos) = match style.transform() {
            FontTransform::None => (0.0, 1.0),
            FontTransform::Rotate90 => (1.0, 0.0),
            FontTransform::Rotate180 => (0.0, -1.0),
            FontTransform::Rotate270 => (-1.0, 0.0),
        };
        let x = f64::from(pos.0) + dx * cos - dy * sin;
        let y = f64::from(pos.1) + dx * sin + dy * cos;
        self.set_fill(color);
        self.content
            .begin_text()
            .set_font(Name(b"F0"), 1.0)
            .set_text_matrix([
                (em * cos) as f32,
                (em * sin) as f32,
                (em * sin) as f32,
                (-em * cos) as f32,
                x as f32,
                y as f32,
            ])
            .show(Str(&encoded))
            .end_text();
        Ok(())
    }
}

/// Draws `draw` on a PDF page of `size` canvas units and returns the PDF.
pub(crate) fn draw_pdf(
    size: (u32, u32),
    scale: f64,
    font_bytes: &'static [u8],
    draw: impl FnOnce(&plotters::prelude::DrawingArea<PdfBackend<'_>, plotters::coord::Shift>) -> Result<(), String>,
) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    {
        let backend = PdfBackend::new(&mut out, size, scale, font_bytes).map_err(|e| e.to_string())?;
        let root = plotters::prelude::IntoDrawingArea::into_drawing_area(backend);
        draw(&root)?;
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use plotters::prelude::*;

    static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

    fn drawing() -> Vec<u8> {
        crate::plot::ensure_font().unwrap();
        // 252 x 150 pt at 300 dpi.
        let scale = 300.0 / 72.0;
        let size = ((252.0 * scale) as u32, (150.0 * scale) as u32);
        draw_pdf(size, scale, FONT, |root| {
            root.fill(&WHITE).map_err(|e| e.to_string())?;
            root.draw(&PathElement::new(vec![(10, 10), (500, 300), (900, 20)], Color::stroke_width(&BLUE, 3)))
                .map_err(|e| e.to_string())?;
            root.draw(&Circle::new((300, 300), 12, RED.mix(0.5).filled())).map_err(|e| e.to_string())?;
            let style = TextStyle::from(("sans-serif", 40.0).into_font()).transform(FontTransform::Rotate270);
            root.draw_text("E (rad) q̂", &style, (60, 400)).map_err(|e| e.to_string())
        })
        .unwrap()
    }

    #[test]
    fn a_page_holds_its_size_in_pt_a_subset_font_and_the_text_as_unicode() {
        let pdf = drawing();
        let text = String::from_utf8_lossy(&pdf);
        assert!(pdf.starts_with(b"%PDF-"));
        assert!(text.contains("/MediaBox [0 0 252 150]"), "{}", &text[..400.min(text.len())]);
        // One Type 0 font over a CIDFontType2 with the subset TrueType program embedded.
        assert_eq!(text.matches("/Subtype /Type0").count(), 1);
        assert!(text.contains("/CIDFontType2") && text.contains("/FontFile2") && text.contains("/Identity-H"));
        let font_name = text.split("/BaseFont /").nth(1).unwrap().split(['\n', ' ', '/']).next().unwrap();
        assert!(font_name.ends_with("+DejaVuSans") && font_name.len() == 17, "{font_name}");
        // The ToUnicode map (uncompressed) maps the drawn glyphs back to their characters: `E`
        // (U+0045) and the combining circumflex (U+0302) among them.
        assert!(text.contains("<0045>") && text.contains("<0302>"), "no Unicode map for the text");
        // Half-transparent fill: one graphics state of opacity 0.5.
        assert!(text.contains("/CA 0.5") && text.contains("/ca 0.5"));
        // Far smaller than the whole font (757 KB): only the glyphs drawn are embedded.
        assert!(pdf.len() < 30_000, "{} bytes", pdf.len());
    }

    #[test]
    fn the_same_drawing_gives_the_same_bytes() {
        assert_eq!(drawing(), drawing());
    }

    #[test]
    fn subset_tags_are_six_capitals_and_follow_the_glyphs() {
        let a = subset_tag(&[0, 5, 9]);
        assert!(a.len() == 6 && a.chars().all(|c| c.is_ascii_uppercase()));
        assert_ne!(a, subset_tag(&[0, 5, 10]));
    }
}
